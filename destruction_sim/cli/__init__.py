"""Command-line tools: dsim and its launcher."""
