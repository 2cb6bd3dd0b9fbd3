"""GLSL shader sources (package data)."""
