"""Tasks the learners act in: the docking task of Section IV (``tasks.docking``)."""
