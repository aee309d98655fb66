"""Stage: evaluation and timing."""
