//! One module per subcommand group.

pub mod bag;
pub mod bench;
pub mod convert;
pub mod demo;
pub mod eval;
pub mod keygen;
pub mod launch;
pub mod map;
pub mod play;
pub mod record;
pub mod render;
pub mod simulate;
pub mod train;
