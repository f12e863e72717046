"""oscillator_server package."""
