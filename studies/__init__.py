"""Study scripts (CONTRIBUTING.md, conventions: studies are code): each importable with run(...) and a __main__ guard."""
