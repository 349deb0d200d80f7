//! URDF reading and writing (filled in below).
