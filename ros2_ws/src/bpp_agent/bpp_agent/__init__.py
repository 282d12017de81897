"""bpp_agent."""
