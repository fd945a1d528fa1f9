"""Learned gain schedulers: training (``agents.train``), per-env/per-algo hyperparameters
(``agents.config``), loading for evaluation (``agents.load``) and the shipped runs (``agents/zoo``)."""
