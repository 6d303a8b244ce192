"""recorder_node placeholder (see issue 9)."""
