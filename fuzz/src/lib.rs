//! The fuzz targets' checks (see `checks`), shared with the workspace test
//! that replays the corpora and saved crashes.

pub mod checks;
