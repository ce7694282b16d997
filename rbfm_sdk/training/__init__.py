"""Corpus building and training recipes."""
