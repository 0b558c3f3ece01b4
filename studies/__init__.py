"""Study scripts (STYLE.md rule 8): each importable with run(...) and a __main__ guard."""
