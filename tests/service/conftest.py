"""Fixtures shared by the service tests (the database and client ones live in tests/conftest.py)."""
