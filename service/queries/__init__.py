"""Database queries, one module per resource (routers stay thin)."""
