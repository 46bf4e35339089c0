"""Shared machinery: artifact cache, released weights, the resumable training loop, scales, seeding, provenance, timing."""
