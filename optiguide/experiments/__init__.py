"""The seed's experiments and the runs users start from the command line."""
