"""Diagnostics beyond the main table: the frame-relabeling experiment's state-only policies (Sec. 3.3)."""
