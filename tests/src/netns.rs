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
