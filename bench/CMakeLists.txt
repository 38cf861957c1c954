# Benchmarks: built with the project, run by hand (see docs/benchmarks.md for commands and figures).
