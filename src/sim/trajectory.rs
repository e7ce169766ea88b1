//! Rendezvous scenarios.
