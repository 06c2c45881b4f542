"""Evaluation: pose error metrics, protocols (seen/unseen), paper-style reports and plots."""
