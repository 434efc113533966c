//! The tether reel driver.
