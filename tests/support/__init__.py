"""Helpers shared by tests of several packages (plain functions, imported as tests.support.<module>),
and the tests of those helpers."""
