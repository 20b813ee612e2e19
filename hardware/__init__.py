"""Everything that touches a device or pretends to: backend interfaces, simulator, drivers."""
