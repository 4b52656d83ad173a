"""Plants that run a :class:`~dacdr.setup.Setup`: the continuous-time linear reference
(``linear``) here; the sampled-data twin and the MuJoCo testbed beside it."""
