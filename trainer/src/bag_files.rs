//! The world of offline training (`macfn train --bags`): recorded bag files instead of running
//! episodes. The first collection yields every file given (the round loop reads, checks and
//! trains on them as on a round's bags), later ones nothing; test episodes cannot be run
//! (give the loop no evaluation episodes), and there are no agents to deploy to.

use std::path::PathBuf;

use macfn_msgs::payload::ActMode;

use crate::rounds::{Collect, Collected, Deploy, External};

/// Bag files as a world; see the module doc.
#[derive(Debug, Clone)]
pub struct BagFiles {
    files: Vec<PathBuf>,
}

impl BagFiles {
    /// The files to train on, in order (a resumed run's own files left out: it reads them again).
    pub fn new(files: Vec<PathBuf>) -> Self {
        Self { files }
    }
}

/// What a [`BagFiles`] world cannot do.
#[derive(Debug, thiserror::Error)]
#[error("recorded bags cannot run {episodes} {mode:?} episodes: run the loop (macfn train without --bags) for test episodes")]
pub struct NoEpisodes {
    pub episodes: usize,
    pub mode: ActMode,
}

impl Collect for BagFiles {
    fn collect(&mut self, episodes: usize, mode: ActMode, _label: &str) -> Result<Collected, External> {
        if mode == ActMode::Greedy {
            return Err(Box::new(NoEpisodes { episodes, mode }));
        }
        Ok(Collected { returns: Vec::new(), files: std::mem::take(&mut self.files) })
    }
}

impl Deploy for BagFiles {
    fn deploy(&mut self, _version: u64, _weights: &[(PathBuf, Vec<u8>)]) -> Result<(), External> {
        Ok(())
    }
}
