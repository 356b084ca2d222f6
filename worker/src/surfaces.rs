//! Surfaces in: read, repair and transform an STL ([`surface`], [`prepare`]), or make one from an
//! image stack ([`imaging`]) or a tubular B-spline fit ([`spline`]) [seed 1.3].

pub mod surface;
pub mod prepare;
pub mod imaging;
pub mod spline;
