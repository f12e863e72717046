"""soil_server package."""
