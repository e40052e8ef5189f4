"""qran_jax: Q-RAN (Q-learning with a Resource Allocating Network) in JAX."""

__version__ = "0.1.0"
