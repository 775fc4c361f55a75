"""The ``megadagger`` command line: one entry point, thin over the library modules."""
