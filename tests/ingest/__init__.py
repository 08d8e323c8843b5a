"""Tests of the HYCOM ingest: reader, synthetic data, events, products."""
