"""pytest collects doctests from the packages too (see pyproject); these files are not modules to import."""

collect_ignore = ["pulsectl/__main__.py", "benchmarks"]
