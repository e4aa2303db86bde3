//! Hosts of a clinic as network namespaces the test makes itself (`ip netns`, veth): every
//! address lives only inside them, and a link can be cut and restored.

use std::process::Command;

/// Runs `ip ARGS`, panicking with its output if it fails.
pub fn ip(args: &[&str]) {
    let output = Command::new("ip").args(args).output().expect("run ip");
    assert!(
        output.status.success(),
        "ip {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&output.stderr)
    );
}

/// Root, and `ip netns`: the namespace tests need both (CI runs as root).
pub fn require_root() {
    // SAFETY: getuid has no preconditions.
    let uid = unsafe { libc::getuid() };
    assert_eq!(
        uid, 0,
        "the clinic's tests make network namespaces: run the suite as root (cargo xtask test \
         does on CI)"
    );
}

/// One point-to-point link between two hosts: a veth pair, an address at each end.
pub struct Link {
    pub a: (String, String),
    pub b: (String, String),
}

/// Named namespaces, removed (with whatever still runs in them) when dropped.
pub struct Hosts {
    pub names: Vec<(String, String)>,
}

impl Hosts {
    /// `hosts` as (host, namespace suffix); the namespaces are `eg<pid>-<suffix>`, so
    /// parallel runs never share one.
    pub fn new(hosts: &[&str]) -> Hosts {
        require_root();
        let pid = std::process::id();
        let names: Vec<(String, String)> = hosts
            .iter()
            .map(|h| ((*h).to_owned(), format!("eg{pid}-{h}")))
            .collect();
        let made = Hosts { names };
        for (_, ns) in &made.names {
            ip(&["netns", "add", ns]);
            ip(&["-n", ns, "link", "set", "lo", "up"]);
        }
        made
    }

    pub fn ns(&self, host: &str) -> &str {
        &self
            .names
            .iter()
            .find(|(h, _)| h == host)
            .unwrap_or_else(|| panic!("no host {host}"))
            .1
    }

    /// A veth pair `dev_a` (in `host_a`, `addr_a`) to `dev_b` (in `host_b`, `addr_b`),
    /// addresses with their prefix (`10.77.1.1/24`). Made inside the namespaces, so the
    /// device names never meet the machine's own.
    pub fn link(
        &self,
        (host_a, dev_a, addr_a): (&str, &str, &str),
        (host_b, dev_b, addr_b): (&str, &str, &str),
    ) -> Link {
        let (ns_a, ns_b) = (self.ns(host_a).to_owned(), self.ns(host_b).to_owned());
        ip(&[
            "link", "add", dev_a, "netns", &ns_a, "type", "veth", "peer", "name", dev_b, "netns",
            &ns_b,
        ]);
        for (ns, dev, addr) in [(&ns_a, dev_a, addr_a), (&ns_b, dev_b, addr_b)] {
            ip(&["-n", ns, "addr", "add", addr, "dev", dev]);
            ip(&["-n", ns, "link", "set", dev, "up"]);
        }
        Link {
            a: (ns_a, dev_a.to_owned()),
            b: (ns_b, dev_b.to_owned()),
        }
    }
}

impl Link {
    /// Takes the link down at its `a` end (the peer sees NO-CARRIER), or brings it back.
    pub fn set_up(&self, up: bool) {
        let (ns, dev) = &self.a;
        ip(&["-n", ns, "link", "set", dev, if up { "up" } else { "down" }]);
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for (_, ns) in &self.names {
            // Whatever a failed test left running in the namespace goes with it.
            if let Ok(out) = Command::new("ip").args(["netns", "pids", ns]).output() {
                for pid in String::from_utf8_lossy(&out.stdout).split_whitespace() {
                    if let Ok(pid) = pid.parse::<i32>() {
                        // SAFETY: plain syscall.
                        unsafe { libc::kill(pid, libc::SIGKILL) };
                    }
                }
            }
            let _ = Command::new("ip").args(["netns", "del", ns]).status();
        }
    }
}

/// A TCP relay inside a namespace that holds every byte `delay` before passing it on: a
/// link's latency, where this kernel has no netem. It listens on `listen` and dials
/// `upstream` from `source`; two threads carry each connection, one per direction. Dropped,
/// it stops accepting and closes the connections it carries.
pub struct DelayRelay {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    /// Bytes carried, both directions.
    pub carried: std::sync::Arc<std::sync::atomic::AtomicU64>,
    sockets: std::sync::Arc<std::sync::Mutex<Vec<std::net::TcpStream>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// Moves the calling thread (only it) into `netns`.
fn enter(netns: &str) -> std::io::Result<()> {
    use std::os::fd::AsRawFd;
    let file = std::fs::File::open(format!("/run/netns/{netns}"))?;
    // SAFETY: a valid namespace fd; setns changes this thread's network namespace alone.
    if unsafe { libc::setns(file.as_raw_fd(), libc::CLONE_NEWNET) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}

/// A TCP connection to `to` from the address `from` (any port).
fn connect_from(
    from: std::net::Ipv4Addr,
    to: std::net::SocketAddrV4,
) -> std::io::Result<std::net::TcpStream> {
    use std::os::fd::FromRawFd;
    let sockaddr = |a: std::net::SocketAddrV4| libc::sockaddr_in {
        sin_family: libc::AF_INET as libc::sa_family_t,
        sin_port: a.port().to_be(),
        sin_addr: libc::in_addr {
            s_addr: u32::from(*a.ip()).to_be(),
        },
        sin_zero: [0; 8],
    };
    let len = std::mem::size_of::<libc::sockaddr_in>() as libc::socklen_t;
    // SAFETY: plain socket calls on a descriptor this function owns until it is wrapped.
    unsafe {
        let fd = libc::socket(libc::AF_INET, libc::SOCK_STREAM | libc::SOCK_CLOEXEC, 0);
        if fd < 0 {
            return Err(std::io::Error::last_os_error());
        }
        let stream = std::net::TcpStream::from_raw_fd(fd);
        let local = sockaddr(std::net::SocketAddrV4::new(from, 0));
        if libc::bind(fd, (&local as *const libc::sockaddr_in).cast(), len) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        let remote = sockaddr(to);
        if libc::connect(fd, (&remote as *const libc::sockaddr_in).cast(), len) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok(stream)
    }
}

/// Carries `from` to `to`, each chunk `delay` after it was read.
fn pump(
    mut from: std::net::TcpStream,
    mut to: std::net::TcpStream,
    delay: std::time::Duration,
    carried: std::sync::Arc<std::sync::atomic::AtomicU64>,
) {
    use std::io::{Read, Write};
    let (tx, rx) = std::sync::mpsc::channel::<(std::time::Instant, Vec<u8>)>();
    std::thread::spawn(move || {
        let mut buffer = vec![0u8; 64 * 1024];
        while let Ok(n) = from.read(&mut buffer) {
            if n == 0
                || tx
                    .send((std::time::Instant::now() + delay, buffer[..n].to_vec()))
                    .is_err()
            {
                break;
            }
        }
    });
    std::thread::spawn(move || {
        for (due, bytes) in rx {
            if let Some(wait) = due.checked_duration_since(std::time::Instant::now()) {
                std::thread::sleep(wait);
            }
            if to.write_all(&bytes).is_err() {
                break;
            }
            carried.fetch_add(bytes.len() as u64, std::sync::atomic::Ordering::Relaxed);
        }
        let _ = to.shutdown(std::net::Shutdown::Write);
    });
}

impl DelayRelay {
    pub fn start(
        netns: &str,
        listen: std::net::SocketAddrV4,
        source: std::net::Ipv4Addr,
        upstream: std::net::SocketAddrV4,
        delay: std::time::Duration,
    ) -> DelayRelay {
        use std::sync::atomic::Ordering;
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let carried = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
        let sockets = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let (ready_tx, ready) = std::sync::mpsc::channel();
        let netns = netns.to_owned();
        let (stopping, counted, held) = (stop.clone(), carried.clone(), sockets.clone());
        let thread = std::thread::spawn(move || {
            let listener = enter(&netns).and_then(|()| {
                let listener = std::net::TcpListener::bind(listen)?;
                listener.set_nonblocking(true)?;
                Ok(listener)
            });
            let listener = match listener {
                Ok(listener) => {
                    let _ = ready_tx.send(Ok(()));
                    listener
                }
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                    return;
                }
            };
            while !stopping.load(Ordering::Relaxed) {
                let client = match listener.accept() {
                    Ok((client, _)) => client,
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                        std::thread::sleep(std::time::Duration::from_millis(5));
                        continue;
                    }
                    Err(_) => break,
                };
                let Ok(server) = connect_from(source, upstream) else {
                    continue;
                };
                let _ = client.set_nonblocking(false);
                for s in [&client, &server] {
                    let _ = s.set_nodelay(true);
                }
                let clones = (client.try_clone(), server.try_clone());
                let (Ok(client_back), Ok(server_back)) = clones else {
                    continue;
                };
                if let (Ok(c), Ok(s)) = (client.try_clone(), server.try_clone()) {
                    held.lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .extend([c, s]);
                }
                pump(client, server, delay, counted.clone());
                pump(server_back, client_back, delay, counted.clone());
            }
        });
        ready
            .recv()
            .expect("the relay's thread")
            .unwrap_or_else(|e| panic!("relay in {}: {e}", listen));
        DelayRelay {
            stop,
            carried,
            sockets,
            thread: Some(thread),
        }
    }
}

impl Drop for DelayRelay {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
        for socket in self
            .sockets
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .drain(..)
        {
            let _ = socket.shutdown(std::net::Shutdown::Both);
        }
    }
}
