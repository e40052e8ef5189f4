"""Pictures: figures of runs and reports (``plots``), episodes replayed (``replay``), drawn (``render``)."""
