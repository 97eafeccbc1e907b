"""Planning core (numpy/torch, no Drake): batched kinodynamic RRT with an MDE constraint."""
