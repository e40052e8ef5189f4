"""The ground layer: checks and statistics that know nothing of learners, tasks or runs."""
