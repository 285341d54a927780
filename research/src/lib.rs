//! Research over run folders: the experiment runner ([`experiment`]: a grid of environments x
//! methods x seeds run as `selftransfer train` or `cluster` processes, one run folder each),
//! the paper's figures and table ([`figures`]), the pre-registered experiments' primary
//! measure ([`evaluation`]), their statistics ([`stats`]) and curves of run folders side by
//! side ([`compare`]). It reads and writes files; it talks to no service.

pub mod compare;
pub mod evaluation;
pub mod experiment;
pub mod figures;
pub mod stats;
