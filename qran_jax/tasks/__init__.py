"""Tasks the learners act in, behind one protocol (``protocol.Task``): the docking task of
Section IV (``tasks.docking``) and any discrete-action gymnax environment as
``"gymnax:NAME"`` (``tasks.gymnax_adapter``, the optional extra). ``get`` turns a config's
``[env] task`` into its ``Task``."""

from __future__ import annotations

import importlib

from qran_jax.tasks.protocol import Task

# name -> the module whose TASK it is (imported on first use)
TASKS = {"docking": "qran_jax.tasks.docking.task"}


GYMNAX_PREFIX = "gymnax:"


def get(name: str) -> Task:
    """The ``Task`` named ``name`` (``[env] task``): one of ``TASKS`` or ``"gymnax:NAME"``.

    Raises:
      ValueError: no task has that name (the message lists those that exist), or the gymnax
        extra is missing or the environment does not fit (``gymnax_adapter.GymnaxError``).
    """
    if name.startswith(GYMNAX_PREFIX):
        return importlib.import_module("qran_jax.tasks.gymnax_adapter").make_task(
            name[len(GYMNAX_PREFIX):])
    if name not in TASKS:
        raise ValueError(f"task = {name!r}: unknown; allowed: {', '.join(TASKS)}, "
                         f"{GYMNAX_PREFIX}NAME (a gymnax environment)")
    return importlib.import_module(TASKS[name]).TASK
