pub mod demo;
pub mod fit;
pub mod golden;
