"""Evaluation: the Human3.6M angle-error protocol (correct and paper-compatible) and arm errors."""
