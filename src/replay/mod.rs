//! One-step and recursive replay of flights against Persistence.
