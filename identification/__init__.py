"""Parameter identification on top of hydrojax (arrives with the [identification] work)."""
