"""Sinks and sources of blocks: the MCAP writer and reader, the Rerun sink."""
