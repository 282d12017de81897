"""The bpp command line: one dispatcher, one module per subcommand."""
