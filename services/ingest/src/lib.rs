//! Frame sources of the ingest service.
