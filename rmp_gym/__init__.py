"""rmp_gym: provably stable, learnable multi-objective robot control."""
