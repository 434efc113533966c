//! Virtual-structure guidance and deployment profiles (SPEC sections 2-5).
