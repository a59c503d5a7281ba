//! plumb-dataset
