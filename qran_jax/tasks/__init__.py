"""Tasks the learners act in, behind one protocol (``protocol.Task``): the docking task of
Section IV (``tasks.docking``). ``get`` turns a config's ``[env] task`` into its ``Task``."""

from __future__ import annotations

import importlib

from qran_jax.tasks.protocol import Task

# name -> the module whose TASK it is (imported on first use)
TASKS = {"docking": "qran_jax.tasks.docking.task"}


def get(name: str) -> Task:
    """The ``Task`` named ``name`` (``[env] task``).

    Raises:
      ValueError: no task has that name (the message lists those that exist).
    """
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; allowed: {', '.join(TASKS)}")
    return importlib.import_module(TASKS[name]).TASK
