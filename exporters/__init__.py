"""Checkpoint → bundle exporters (installed as ``rbfm_sdk.exporters``)."""
