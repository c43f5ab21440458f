"""The knowledge base: it memorizes every human intervention and reloads it when the situation
comes back (the paper's Sec. 4.3).

* :mod:`~hmrcs_marl.agents.knowledge_base.agent` — :class:`KnowledgeBaseAgent` (an operator
  wrapped with the memory), its config, the eq-16 situation frame and key, the memory index;
* :mod:`~hmrcs_marl.agents.knowledge_base.store` — the SQLite file it keeps its memories in;
* :mod:`~hmrcs_marl.agents.knowledge_base.lstm` — the peephole bi-LSTM each memory trains.
"""
