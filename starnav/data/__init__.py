"""Datasets: the folder layout and labels, the check, the split and the summary."""
