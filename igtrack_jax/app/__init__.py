"""The application layer: command line, input parsing, file formats, plots, studies
and the benchmark. It imports the core; the core never imports it."""
