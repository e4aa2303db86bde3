//! `eyegate keys generate`: a room's keys.

use std::path::PathBuf;

use clap::Subcommand;

#[derive(Subcommand, Debug)]
pub enum KeysCommand {
    /// Make a room's keys in a new directory: an Ed25519 key pair per node of the launch
    /// file, the launcher's and each operator's (mode 600), and the trust file of their
    /// public keys and what each may publish.
    Generate {
        dir: PathBuf,
        /// The launch file whose nodes get keys.
        #[arg(long)]
        launch: PathBuf,
        /// An operator to make a key for (repeatable; default: one named "operator").
        #[arg(long = "operator", value_name = "NAME")]
        operators: Vec<String>,
    },
}

pub fn run(command: KeysCommand) -> anyhow::Result<()> {
    match command {
        KeysCommand::Generate {
            dir,
            launch,
            operators,
        } => crate::keys::generate(&dir, &launch, &operators),
    }
}
