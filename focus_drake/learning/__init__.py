"""Learning core (pure torch, no Drake): dynamics MLP, MDE, losses, trainers, checkpoints."""
