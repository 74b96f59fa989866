"""Tactile exploration: grid planning, the press controller, session recording and replay."""
