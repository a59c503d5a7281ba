//! plumb-bundle
