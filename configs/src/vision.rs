//! Position determination: camera, marker layout and tracking settings.
