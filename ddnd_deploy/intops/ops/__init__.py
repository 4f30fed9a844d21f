"""One spec class per integer op, grouped by family (see intops/spec.py for what a spec gives)."""
