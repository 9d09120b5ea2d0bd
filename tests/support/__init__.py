"""What several test modules share: the tiny scenario, the test radio, the system runs, launcher helpers."""
