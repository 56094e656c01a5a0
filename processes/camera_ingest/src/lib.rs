//! Camera ingest (being written).
