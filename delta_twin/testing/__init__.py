"""Test fixtures shipped with the package: synthetic measurements with hidden effects.

Not a runtime module: nothing under core/, effects/, plant/, io/ or twin/ imports it.
"""
