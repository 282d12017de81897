"""bpp_sim."""
