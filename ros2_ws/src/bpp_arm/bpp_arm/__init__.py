"""bpp_arm."""
