"""Offline behaviour data: the canonical episode layout, importers, registry."""
