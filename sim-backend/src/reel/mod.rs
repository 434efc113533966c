//! The tether reel's simulated twin.
