"""The `snce-nav` command line."""
