"""One module per CLI command: each builds what it reports and returns text or
result objects; :mod:`qfit.cli` prints them."""
