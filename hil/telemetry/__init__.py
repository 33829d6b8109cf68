"""Telemetry and the operator interface over Zenoh: key expressions, the versioned schema, the daemon's
publisher (never blocking the loop), the operator queryable, and the echo / record / plot tools.

docs/telemetry.md is the reference: every key, every field with its unit, the deployment."""
