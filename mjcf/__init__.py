"""MJCF assets shipped with dacdr (installed as ``dacdr.mjcf``)."""
