"""Turning runs into science: Section V's claims, verdicts, studies, calibration, probes."""
