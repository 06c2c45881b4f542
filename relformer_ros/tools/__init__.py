"""Command-line tools: thin CLIs over importable functions."""
