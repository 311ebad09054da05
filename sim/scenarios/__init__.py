"""The registered scenarios, one versioned module each (its docstring is its card)."""
