"""The knowledge base: it memorizes every human intervention and reloads it when the situation
comes back (the paper's Sec. 4.3).

* :mod:`~hmrcs_marl.agents.knowledge_base.agent` — :class:`KnowledgeBaseAgent` (an operator
  wrapped with the memory: recognise, memorize, reload) and its config;
* :mod:`~hmrcs_marl.agents.knowledge_base.situation` — the situation frame the data vector Γ
  (eq 16) is expressed in, the situation key, and :class:`MemoryIndex`, which matches a key
  against the stored memories;
* :mod:`~hmrcs_marl.agents.knowledge_base.store` — the SQLite file it keeps its memories in;
* :mod:`~hmrcs_marl.agents.knowledge_base.lstm` — the peephole bi-LSTM each memory trains.
"""
