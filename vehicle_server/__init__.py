"""vehicle_server package."""
