"""Recording in the loop (what mowerd receives and sends) and replay through the core."""
