"""Storage: run folders, their logs, the checkpoint format and model files.

Files to data and back, nothing more: this package imports nothing from training (the
trainer turns its state into the snapshots written here, and back).
"""
