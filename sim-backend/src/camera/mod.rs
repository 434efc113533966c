//! The overhead camera renderer.
