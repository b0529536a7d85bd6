"""Foxglove: the scene messages, their JSON Schemas, and the layout."""
