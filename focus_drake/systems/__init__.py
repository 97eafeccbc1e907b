"""Reusable Drake systems (thin adapters over the pure cores)."""
