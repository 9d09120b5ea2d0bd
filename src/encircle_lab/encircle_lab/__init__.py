"""The lab: what drives runs and studies them (harness, launcher, CLI, recordings, report, experiments, benchmark)."""
