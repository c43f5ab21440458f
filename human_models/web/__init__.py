"""A person as the operator, at a browser console: :mod:`~hmrcs_marl.human_models.web.server`
(the page's server and the human model it feeds); the page itself is ``console/``."""
