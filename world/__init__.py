"""World simulator role: ground truth, independent collision audit, run records and figures."""
