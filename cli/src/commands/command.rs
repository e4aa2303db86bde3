//! `eyegate command`: an operator's command to the arbiter, sealed with that operator's own
//! key (`keys/operators/<name>.key`), and the arbiter's answer from `events`.

use std::path::PathBuf;
use std::sync::mpsc;
use std::time::Duration;

use anyhow::Context;
use clap::{Args, ValueEnum};

use messages::{Command, Event, EventKind, Names, Room};
use transport::{Bus, BusConfig, Identity, ZenohMode};

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum Action {
    Arm,
    Disarm,
    SetReference,
    /// Clear latched system faults (they latch again if still present).
    Reset,
    /// Set a camera's LED strobe pulse (--camera, --duration-us; 0 turns it off): answered
    /// by that camera's node.
    Strobe,
}

#[derive(Args, Debug)]
pub struct CommandArgs {
    pub action: Action,
    /// Take the room, the router's endpoint and the keys from this launch file.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["room", "connect"])]
    pub launch: Option<PathBuf>,
    #[arg(long)]
    pub room: Option<String>,
    /// The room's Zenoh router, e.g. tcp/127.0.0.1:7447.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// The room's keys directory: trust.toml and operators/<name>.key (default: the launch
    /// file's `keys`).
    #[arg(long, value_name = "DIR")]
    pub keys: Option<PathBuf>,
    /// Who gives the command: an operator of the room's trust file, whose key signs it.
    #[arg(long, default_value = crate::keys::DEFAULT_OPERATOR)]
    pub operator: String,
    /// How long to wait for the answer.
    #[arg(long, default_value_t = 3.0)]
    pub wait_s: f64,
    /// strobe: which camera's LED.
    #[arg(long, required_if_eq("action", "strobe"))]
    pub camera: Option<messages::CameraId>,
    /// strobe: the LED pulse within each exposure, microseconds (0: off).
    #[arg(long, required_if_eq("action", "strobe"))]
    pub duration_us: Option<u32>,
}

/// An operator's connection to a room: the bus as that operator, their key signing what
/// they send (commands, and a session's steps as events).
pub struct Console {
    pub bus: Bus,
    pub room: Room,
    pub operator: String,
    pub keys: crate::keys::KeyDir,
    /// One publisher for every command: its sequence numbers rise from one command to the
    /// next, which the receivers' replay check demands.
    commands: transport::Publisher<messages::OperatorCommand>,
}

impl Console {
    /// Connects as `operator` to the room of `launch` (or of `room` at `connect`), with the
    /// keys of `keys` (default: the launch file's).
    pub fn open(
        launch: Option<&std::path::Path>,
        room: Option<&str>,
        connect: &[String],
        keys: Option<PathBuf>,
        operator: &str,
    ) -> anyhow::Result<Console> {
        Console::open_as(launch, room, connect, keys, operator, None)
    }

    /// As [`Console::open`], with the operator's key given (the monitor's page hands over
    /// the key its operator signed in with) rather than read from `operators/<name>.key`.
    pub fn open_as(
        launch: Option<&std::path::Path>,
        room: Option<&str>,
        connect: &[String],
        keys: Option<PathBuf>,
        operator: &str,
        secret: Option<messages::SecretKey>,
    ) -> anyhow::Result<Console> {
        let (room, connect, keys) = match launch {
            Some(file) => {
                let (room, listen, file_keys) = crate::launchfile::room_endpoints_keys(file)?;
                (room, listen, keys.or(file_keys))
            }
            None => (
                Room::new(room.context("--room or --launch")?)?,
                connect.to_vec(),
                keys,
            ),
        };
        anyhow::ensure!(
            !connect.is_empty(),
            "--connect or --launch: where is the room's router?"
        );
        let keys = crate::keys::KeyDir(keys.context("--keys DIR or a launch file with `keys`")?);
        let trust = keys.load_trust()?;
        anyhow::ensure!(
            trust.room() == &room,
            "{}: the trust file is room {:?}'s, not {room:?}'s",
            keys.trust().display(),
            trust.room().as_str()
        );
        let secret = match secret {
            Some(secret) => secret,
            None => messages::SecretKey::load(&keys.operator(operator))?,
        };
        let signer = keys.operator_signer_of(operator, &trust, &secret)?;
        let credentials = transport::Credentials {
            user: crate::access::operator_user(operator),
            password: secret.bus_password(room.as_str()),
        };
        let bus = Bus::open(
            &BusConfig {
                mode: ZenohMode::Client,
                listen: Vec::new(),
                connect,
                low_latency: true,
                tls: None,
                remote_links: false,
                credentials: Some(credentials),
                policy: None,
                receive_buffer: None,
            },
            Names::new(room.clone()),
            Identity::new(Some(signer), Some(trust)),
        )
        .context("zenoh session")?;
        let commands = bus.publisher(&bus.names().command())?;
        Ok(Console {
            bus,
            room,
            operator: operator.to_owned(),
            keys,
            commands,
        })
    }

    /// Sends `command` once and waits up to `wait` for its answer (the arbiter's, or the
    /// camera node's for a strobe): the answering event, or None.
    pub fn command(&self, command: Command, wait: Duration) -> anyhow::Result<Option<Event>> {
        // The strobe is the camera node's to answer, everything else the arbiter's.
        let strobe = matches!(command, Command::SetStrobe { .. });
        let (tx, rx) = mpsc::channel();
        let _events = self
            .bus
            .subscribe(&self.bus.names().events(), move |_, event| {
                if let Ok(event) = event
                    && matches!(
                        event.kind,
                        EventKind::CommandAccepted { .. } | EventKind::CommandRejected { .. }
                    )
                    // The camera nodes answer strobes alone (and refuse the others' replays).
                    && strobe == event.text.starts_with("strobe")
                {
                    let _ = tx.send(event);
                }
            })?;
        // Zenoh declares the routes of a new subscription asynchronously: let them settle
        // before the one put (a command is never repeated: a repeat would be a replay).
        std::thread::sleep(Duration::from_millis(300));
        nodekit::issue_command(&self.commands, &self.operator, command)?;
        Ok(rx.recv_timeout(wait).ok())
    }
}

pub fn run(args: &CommandArgs) -> anyhow::Result<std::process::ExitCode> {
    let console = Console::open(
        args.launch.as_deref(),
        args.room.as_deref(),
        &args.connect,
        args.keys.clone(),
        &args.operator,
    )?;
    let command = match args.action {
        Action::Arm => Command::Arm,
        Action::Disarm => Command::Disarm,
        Action::SetReference => Command::SetReference,
        Action::Reset => Command::ResetLatch,
        Action::Strobe => Command::SetStrobe {
            camera: args.camera.context("strobe: --camera left|right")?,
            duration_us: args.duration_us.context("strobe: --duration-us N")?,
        },
    };
    let strobe = matches!(command, Command::SetStrobe { .. });
    match console.command(command, Duration::from_secs_f64(args.wait_s.max(0.1)))? {
        Some(event) => {
            println!("{}", event.text);
            Ok(match event.kind {
                EventKind::CommandAccepted { .. } => std::process::ExitCode::SUCCESS,
                _ => std::process::ExitCode::from(1),
            })
        }
        None => {
            eprintln!(
                "eyegate: no answer from the {} of room {} within {} s",
                if strobe { "camera" } else { "arbiter" },
                console.room,
                args.wait_s
            );
            Ok(std::process::ExitCode::from(1))
        }
    }
}
