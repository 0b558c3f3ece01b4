"""Study scripts (issue 5): each importable with run(...) and a __main__ guard."""
