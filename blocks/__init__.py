"""Blocks: the paper's system as python-control NonlinearIOSystem blocks."""
