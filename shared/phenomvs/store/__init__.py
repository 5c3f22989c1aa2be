"""The service's persistence: data model, database sessions, artifact storage, settings."""
