"""Runs: agents packed into stacks, run folders and their manifest, the one resume policy,
locks, and the worker processes that train stacks (with their signal handling)."""
