//! A password typed at the terminal without echo, twice; or one line of standard input when
//! it is not a terminal (a script's).

use std::io::{BufRead, IsTerminal, Write};

/// Terminal echo off until dropped, whatever happens meanwhile.
struct NoEcho(libc::termios);

impl NoEcho {
    fn new() -> std::io::Result<NoEcho> {
        // SAFETY: termios is plain data; tcgetattr fills it for stdin.
        let mut saved: libc::termios = unsafe { std::mem::zeroed() };
        // SAFETY: valid fd and pointer.
        if unsafe { libc::tcgetattr(libc::STDIN_FILENO, &mut saved) } != 0 {
            return Err(std::io::Error::last_os_error());
        }
        let mut quiet = saved;
        quiet.c_lflag &= !libc::ECHO;
        quiet.c_lflag |= libc::ECHONL;
        // SAFETY: valid fd and pointer.
        if unsafe { libc::tcsetattr(libc::STDIN_FILENO, libc::TCSANOW, &quiet) } != 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok(NoEcho(saved))
    }
}

impl Drop for NoEcho {
    fn drop(&mut self) {
        // SAFETY: restores what tcgetattr read.
        unsafe { libc::tcsetattr(libc::STDIN_FILENO, libc::TCSANOW, &self.0) };
    }
}

fn read_line() -> anyhow::Result<String> {
    let mut line = String::new();
    std::io::stdin().lock().read_line(&mut line)?;
    Ok(line.trim_end_matches(['\r', '\n']).to_owned())
}

/// Asks for `what` (twice on a terminal, the two must agree).
pub fn ask(what: &str) -> anyhow::Result<String> {
    if !std::io::stdin().is_terminal() {
        return read_line();
    }
    let _quiet = NoEcho::new()?;
    eprint!("{what}: ");
    std::io::stderr().flush()?;
    let first = read_line()?;
    eprint!("{what} again: ");
    std::io::stderr().flush()?;
    let second = read_line()?;
    anyhow::ensure!(first == second, "the two passwords differ: nothing changed");
    Ok(first)
}
