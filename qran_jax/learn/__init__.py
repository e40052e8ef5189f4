"""Learners: the function approximators (RAN, MLP) and the Q-learning rule (Section III)."""
