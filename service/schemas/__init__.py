"""Pydantic bodies and answers of the API, one module per resource."""
