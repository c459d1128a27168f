//! rapidfix: kinematic calibration of ABB robots and compensation of offline-programmed RAPID
//! modules.
//!
//! The library is cut by stage; the `rapidfix` binary only parses arguments and calls it.
//!
//! | stage | module |
//! |---|---|
//! | chains of elementary transforms, FK, identification Jacobian | [`kinematics`] |
//! | built-in robots (ABB, UR presets), ABB type strings | [`robots`] |
//! | DH tables (standard, modified) into complete, continuous models | [`dh`] |
//! | closed-form nominal inverse kinematics, ABB confdata | [`ik`] |
//! | model / calibration JSON files (SPEC §9) | [`model_file`] |
//! | measurement CSV files (SPEC §9) | [`measurements`] |
//! | rigid registration of the measuring device (Kabsch) | [`registration`] |
//! | Levenberg-Marquardt identification | [`identification`] |
//! | identifiability analysis: scaling, SVD, parameter removal | [`identifiability`] |
//! | simulated robots and measurements (SPEC §5) | [`simulation`] |
//! | the whole calibration pipeline | [`calibration`] |
//! | Pose Redefinition of targets, gauge, verification | [`compensation`] |
//! | gravity compliance of joints 2, 3: mass tables, torques, payloads | [`compliance`] |
//! | the pre-deployment verdict on a program (`rapidfix check`) | [`check`] |
//! | measurement planning: pose selection by observability, RAPID module | [`planning`] |
//! | text reports; HTML report directories with charts and CSV | [`report`] |
//! | Monte Carlo studies (accuracy vs points, noise, model choice) | [`study`] |
//! | RAPID lexer, parser and byte-exact rewriter | [`rapid`] |
//! | ABB controller backups: folders, MOC.cfg, backinfo.txt | [`backup`] |
//!
//! Units everywhere inside: lengths in mm, angles in rad. Degrees only at the ABB boundaries.
#![warn(missing_docs)]

pub mod backup;
pub mod calibration;
pub mod check;
pub mod compensation;
pub mod compliance;
pub mod dh;
pub mod fsutil;
pub mod identifiability;
pub mod identification;
pub mod ik;
pub mod kinematics;
pub mod limits;
pub mod measurements;
pub mod memory;
pub mod model_file;
pub mod output_guard;
pub mod planning;
pub mod rapid;
pub mod registration;
pub mod report;
pub mod robots;
pub mod simulation;
pub mod stats;
pub mod study;
