"""Learners: the function approximators (RAN, MLP, tile coding) and the Q-learning rule (Section III)."""
