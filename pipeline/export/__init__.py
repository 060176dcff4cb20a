"""Export: the cloud and the mesh written to ``exports/`` in the formats other tools read."""
