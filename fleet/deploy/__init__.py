"""Deployment: docker-compose files, generated fleets, credentials and TLS."""
