"""Training and evaluation entry points: ``python -m train.ppo``, ``train.evaluate``,
``train.study``."""
