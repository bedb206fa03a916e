"""Training and evaluation entry points: ``python -m train.ppo`` and ``python -m train.evaluate``."""
