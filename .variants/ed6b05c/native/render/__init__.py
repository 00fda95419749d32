"""Renderer state kept from frame to frame: geometry pool, film, progressive passes, the registry."""
