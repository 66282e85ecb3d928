"""Ingest: format readers, validation, georegistration and motion, written in one transaction."""
