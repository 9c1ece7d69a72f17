"""Command-line entry points: collect, train, evaluate, replicate (each a thin ``main()``)."""
