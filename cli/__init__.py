"""The `ddmr` command line: one thin module per subcommand, library code does the work."""
