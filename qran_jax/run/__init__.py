"""Runs: one agent's life, the vmapped and sharded engine, configs, checkpoints, files on disk."""
