"""Run orchestration: the coupled push phase and the free flight (simulate), one run end to end (runner)."""
