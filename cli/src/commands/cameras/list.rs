//! `eyegate cameras list`: the GenICam cameras (GigE Vision, USB3 Vision) this host sees.

use std::process::ExitCode;

pub fn run() -> anyhow::Result<ExitCode> {
    let devices = genicam::list();
    if devices.is_empty() {
        println!(
            "no GenICam camera visible. USB3 Vision: is the camera plugged into a USB 3 port, \
             and do the udev rules give you access (README, \"Cameras\")? GigE Vision: is the \
             camera on this PC's subnet and the firewall open for UDP 3956?"
        );
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "{:<32} {:<12} {:<20} {:<16} {:<11} address",
        "device id", "vendor", "model", "serial", "interface"
    );
    for d in devices {
        println!(
            "{:<32} {:<12} {:<20} {:<16} {:<11} {}",
            d.id, d.vendor, d.model, d.serial, d.protocol, d.address
        );
    }
    Ok(ExitCode::SUCCESS)
}
