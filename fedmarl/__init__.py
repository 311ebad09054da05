"""fedmarl."""
