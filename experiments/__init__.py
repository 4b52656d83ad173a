"""Experiment files shipped with dacdr (installed as ``dacdr.experiments``)."""
