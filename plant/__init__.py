"""Network data and device models (pure), the integrator, and the plant server process."""
