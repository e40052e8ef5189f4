"""Pictures: figures of runs and reports (``plots``) and replayed episodes (``render``)."""
