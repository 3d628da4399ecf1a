"""Training: YAML config, motion sequences for each format, the checkpointing/resuming trainer."""
