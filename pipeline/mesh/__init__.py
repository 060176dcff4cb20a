"""Surface reconstruction: the simplified cloud → a triangle mesh (object frame, mm)."""
