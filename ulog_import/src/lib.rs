//! PX4 ULog importer.
