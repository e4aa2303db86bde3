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
    /// Give an operator a password for the monitor's sign-in: their key (operators/NAME.key,
    /// checked against the trust file) sealed under it (Argon2id) in DIR/accounts.toml, mode
    /// 600. The monitor the launcher starts then asks for the password, not the key; hand
    /// the control-room PC accounts.toml and trust.toml, not operators/. Setting it again
    /// replaces the operator's password.
    Account {
        dir: PathBuf,
        /// The operator, as the trust file names them.
        name: String,
        /// Read the password from this file's first line (default: asked twice on the
        /// terminal, or one line of standard input when it is not a terminal).
        #[arg(long, value_name = "FILE")]
        password_file: Option<PathBuf>,
        /// Remove the operator's account instead.
        #[arg(long, conflicts_with = "password_file")]
        remove: bool,
    },
}

pub fn run(command: KeysCommand) -> anyhow::Result<()> {
    match command {
        KeysCommand::Generate {
            dir,
            launch,
            operators,
        } => crate::keys::generate(&dir, &launch, &operators),
        KeysCommand::Account {
            dir,
            name,
            password_file,
            remove,
        } => account(
            &crate::keys::KeyDir(dir),
            &name,
            password_file.as_deref(),
            remove,
        ),
    }
}

fn account(
    keys: &crate::keys::KeyDir,
    name: &str,
    password_file: Option<&std::path::Path>,
    remove: bool,
) -> anyhow::Result<()> {
    use anyhow::Context;
    let path = keys.accounts();
    let mut accounts = if path.exists() {
        accounts::Accounts::load(&path)?
    } else {
        accounts::Accounts::default()
    };
    if remove {
        anyhow::ensure!(
            accounts.operator.remove(name).is_some(),
            "{}: no account of {name:?}",
            path.display()
        );
        accounts.save(&path)?;
        println!("removed {name:?}'s account from {}", path.display());
        return Ok(());
    }
    let trust = keys.load_trust()?;
    // The key must be the trust file's for that operator: an account of another key would
    // sign in and then have every command refused.
    keys.operator_signer(name, &trust)?;
    let secret = messages::SecretKey::load(&keys.operator(name))?;
    let password = match password_file {
        Some(file) => std::fs::read_to_string(file)
            .with_context(|| format!("--password-file {}", file.display()))?
            .lines()
            .next()
            .unwrap_or_default()
            .to_owned(),
        None => crate::password::ask(&format!("{name}'s password"))?,
    };
    let account = accounts::Account::seal(&secret, &password)?;
    accounts.operator.insert(name.to_owned(), account);
    accounts.save(&path)?;
    println!(
        "{name:?} signs in to the monitor with that password ({}; {} accounts)",
        path.display(),
        accounts.operator.len()
    );
    Ok(())
}
