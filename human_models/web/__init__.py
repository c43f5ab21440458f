"""A person as the operator, at a browser console (the page itself is ``console/``):

* :mod:`~hmrcs_marl.human_models.web.protocol` — the messages between the page and the
  server, their validation and bounds;
* :mod:`~hmrcs_marl.human_models.web.server` — the page's aiohttp server
  (:class:`~hmrcs_marl.human_models.web.server.Console`: the page, its WebSocket, the pace of
  the steps) and its defences (the token, the Host and Origin checks, the CSP);
* :mod:`~hmrcs_marl.human_models.web.operator` — the human model the page feeds
  (:class:`~hmrcs_marl.human_models.web.operator.WebOperator`).
"""
