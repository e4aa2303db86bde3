//! A lab PKI for the clinic's mutual-TLS links (docs/clinic.md): a CA, and a certificate per
//! host naming the addresses it is reached at. A hospital's own PKI replaces it: the launch
//! file names the PEM files, whoever made them.

use std::fs;
use std::io::Write;
use std::net::IpAddr;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use anyhow::Context;
use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose, PublicKeyData, SanType,
};
use time::{Duration, OffsetDateTime};
use x509_parser::prelude::{FromDer, GeneralName, ParsedExtension, X509Certificate};

/// A PKI directory: `ca.pem`, `ca.key`, and `<name>.pem`, `<name>.key` per host.
pub struct PkiDir(pub PathBuf);

impl PkiDir {
    pub fn ca(&self) -> PathBuf {
        self.0.join("ca.pem")
    }
    pub fn ca_key(&self) -> PathBuf {
        self.0.join("ca.key")
    }
    pub fn cert(&self, name: &str) -> PathBuf {
        self.0.join(format!("{name}.pem"))
    }
    pub fn key(&self, name: &str) -> PathBuf {
        self.0.join(format!("{name}.key"))
    }
}

/// `eyegate pki init DIR`: a new CA (ECDSA P-256). Refuses to replace one.
pub fn init(dir: &PkiDir, name: &str, days: u32) -> anyhow::Result<()> {
    anyhow::ensure!(
        !dir.ca().exists() && !dir.ca_key().exists(),
        "{} exists: a CA is never overwritten (every certificate it issued would be orphaned)",
        dir.ca().display()
    );
    fs::create_dir_all(&dir.0).with_context(|| format!("creating {}", dir.0.display()))?;
    let key = KeyPair::generate()?;
    let mut params = CertificateParams::default();
    params.distinguished_name = named(name);
    params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    (params.not_before, params.not_after) = validity(days);
    let cert = params.self_signed(&key)?;
    write_new(&dir.ca_key(), &key.serialize_pem(), 0o600)?;
    write_new(&dir.ca(), &cert.pem(), 0o644)?;
    Ok(())
}

/// `eyegate pki issue DIR --name N --ip A --dns D`: a host's certificate, valid as server
/// and client, naming the addresses other hosts dial (checked on connect).
pub fn issue(
    dir: &PkiDir,
    name: &str,
    ips: &[IpAddr],
    dns: &[String],
    days: u32,
) -> anyhow::Result<()> {
    anyhow::ensure!(
        !name.is_empty()
            && name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_'),
        "certificate name {name:?}: letters, digits, '-' and '_' only (it names the files)"
    );
    anyhow::ensure!(
        !ips.is_empty() || !dns.is_empty(),
        "certificate {name}: give the addresses other hosts dial it at (--ip, --dns): a \
         link checks the name it dialled against them"
    );
    for path in [dir.cert(name), dir.key(name)] {
        anyhow::ensure!(
            !path.exists(),
            "{} exists: certificates are never overwritten",
            path.display()
        );
    }
    let ca_pem = read(&dir.ca())?;
    let ca_key = KeyPair::from_pem(&read_secret(&dir.ca_key())?)
        .with_context(|| format!("{}: not a private key", dir.ca_key().display()))?;
    let issuer = Issuer::from_ca_cert_pem(&ca_pem, ca_key)
        .with_context(|| format!("{}: not a CA certificate", dir.ca().display()))?;
    let key = KeyPair::generate()?;
    let mut params = CertificateParams::default();
    params.distinguished_name = named(name);
    params.subject_alt_names = ips.iter().map(|ip| SanType::IpAddress(*ip)).collect();
    for d in dns {
        params.subject_alt_names.push(SanType::DnsName(
            d.clone()
                .try_into()
                .with_context(|| format!("--dns {d:?}"))?,
        ));
    }
    params.key_usages = vec![
        KeyUsagePurpose::DigitalSignature,
        KeyUsagePurpose::KeyEncipherment,
    ];
    params.extended_key_usages = vec![
        ExtendedKeyUsagePurpose::ServerAuth,
        ExtendedKeyUsagePurpose::ClientAuth,
    ];
    params.use_authority_key_identifier_extension = true;
    (params.not_before, params.not_after) = validity(days);
    let cert = params.signed_by(&key, &issuer)?;
    write_new(&dir.key(name), &key.serialize_pem(), 0o600)?;
    write_new(&dir.cert(name), &cert.pem(), 0o644)?;
    Ok(())
}

/// What `eyegate check` verifies of a host's TLS files before any link is tried: the CA is
/// a CA and valid, the certificate is the CA's, valid now, its key's, and names `addresses`
/// (the host's non-loopback listen addresses, which the other hosts dial).
pub fn verify(
    ca: &Path,
    cert: &Path,
    key: &Path,
    addresses: &[String],
) -> anyhow::Result<CertificateFacts> {
    let ca_der = pem_der(ca)?;
    let (_, ca_cert) = X509Certificate::from_der(&ca_der)
        .map_err(|e| anyhow::anyhow!("{}: not an X.509 certificate: {e}", ca.display()))?;
    anyhow::ensure!(
        ca_cert.is_ca(),
        "{}: not a CA certificate (no basic constraints with CA:true)",
        ca.display()
    );
    anyhow::ensure!(
        ca_cert.validity().is_valid(),
        "{}: the CA is not valid now (valid {} to {})",
        ca.display(),
        ca_cert.validity().not_before,
        ca_cert.validity().not_after
    );
    let der = pem_der(cert)?;
    let (_, parsed) = X509Certificate::from_der(&der)
        .map_err(|e| anyhow::anyhow!("{}: not an X.509 certificate: {e}", cert.display()))?;
    parsed
        .verify_signature(Some(ca_cert.public_key()))
        .map_err(|e| {
            anyhow::anyhow!(
                "{}: not issued by the CA {} ({e})",
                cert.display(),
                ca.display()
            )
        })?;
    let validity = parsed.validity();
    anyhow::ensure!(
        validity.is_valid(),
        "{}: not valid now (valid {} to {})",
        cert.display(),
        validity.not_before,
        validity.not_after
    );
    let key_pair = KeyPair::from_pem(&read_secret(key)?)
        .with_context(|| format!("{}: not a private key", key.display()))?;
    anyhow::ensure!(
        key_pair.subject_public_key_info() == parsed.tbs_certificate.subject_pki.raw,
        "{}: not the key of {}",
        key.display(),
        cert.display()
    );
    let names = subject_names(&parsed);
    for address in addresses {
        anyhow::ensure!(
            names.iter().any(|n| n == address),
            "{}: does not name {address}, where other hosts dial this host (it names {}; \
             issue one with `eyegate pki issue DIR --name <host> --ip {address}`)",
            cert.display(),
            if names.is_empty() {
                "nothing".to_owned()
            } else {
                names.join(", ")
            }
        );
    }
    let not_after = validity.not_after.to_datetime();
    let common_name = parsed
        .subject()
        .iter_common_name()
        .next()
        .and_then(|cn| cn.as_str().ok())
        .map(str::to_owned);
    Ok(CertificateFacts {
        names,
        common_name,
        days_left: (not_after - OffsetDateTime::now_utc()).whole_days(),
    })
}

/// What a checked certificate says, for the check's report.
#[derive(Debug)]
pub struct CertificateFacts {
    pub names: Vec<String>,
    /// The subject's common name: the other hosts' access control knows a host by it.
    pub common_name: Option<String>,
    pub days_left: i64,
}

fn subject_names(cert: &X509Certificate<'_>) -> Vec<String> {
    let mut names = Vec::new();
    for extension in cert.extensions() {
        if let ParsedExtension::SubjectAlternativeName(san) = extension.parsed_extension() {
            for name in &san.general_names {
                match name {
                    GeneralName::DNSName(d) => names.push((*d).to_owned()),
                    GeneralName::IPAddress(bytes) => {
                        let ip = match bytes.len() {
                            4 => <[u8; 4]>::try_from(*bytes).ok().map(IpAddr::from),
                            16 => <[u8; 16]>::try_from(*bytes).ok().map(IpAddr::from),
                            _ => None,
                        };
                        names.extend(ip.map(|ip| ip.to_string()));
                    }
                    _ => {}
                }
            }
        }
    }
    names
}

fn named(name: &str) -> DistinguishedName {
    let mut dn = DistinguishedName::new();
    dn.push(DnType::CommonName, name);
    dn.push(DnType::OrganizationName, "eyegate");
    dn
}

fn validity(days: u32) -> (OffsetDateTime, OffsetDateTime) {
    // An hour's slack before now: hosts whose clocks differ a little still accept it.
    let now = OffsetDateTime::now_utc();
    (now - Duration::hours(1), now + Duration::days(days.into()))
}

fn read(path: &Path) -> anyhow::Result<String> {
    fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))
}

/// A private key readable by others is refused, as the nodes' keys are.
fn read_secret(path: &Path) -> anyhow::Result<String> {
    nodekit::read_private(path)
}

fn pem_der(path: &Path) -> anyhow::Result<Vec<u8>> {
    let text = read(path)?;
    let (_, pem) = x509_parser::pem::parse_x509_pem(text.as_bytes())
        .map_err(|e| anyhow::anyhow!("{}: not a PEM certificate: {e}", path.display()))?;
    Ok(pem.contents)
}

/// A new file (never an existing one) with `mode`, synced: 0o600 for keys, 0o644 for
/// certificates.
fn write_new(path: &Path, text: &str, mode: u32) -> anyhow::Result<()> {
    let mut file = fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(path)
        .with_context(|| format!("creating {}", path.display()))?;
    file.write_all(text.as_bytes())
        .and_then(|()| file.sync_all())
        .with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn fresh(tag: &str) -> PkiDir {
        let dir = std::env::temp_dir().join(format!("eyegate-pki-{tag}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        PkiDir(dir)
    }

    #[test]
    fn an_issued_certificate_verifies_against_its_ca_and_names_its_addresses() {
        let pki = fresh("good");
        init(&pki, "test CA", 30).unwrap();
        let ip: IpAddr = "10.77.1.1".parse().unwrap();
        issue(&pki, "treatment", &[ip], &["treatment.local".into()], 10).unwrap();
        let facts = verify(
            &pki.ca(),
            &pki.cert("treatment"),
            &pki.key("treatment"),
            &["10.77.1.1".into(), "treatment.local".into()],
        )
        .unwrap();
        assert_eq!(facts.names, ["10.77.1.1", "treatment.local"]);
        assert!((9..=10).contains(&facts.days_left), "{facts:?}");
        let mode = fs::metadata(pki.key("treatment"))
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(mode & 0o777, 0o600);

        // Nothing is overwritten.
        assert!(init(&pki, "again", 30).is_err());
        assert!(issue(&pki, "treatment", &[ip], &[], 10).is_err());
        fs::remove_dir_all(&pki.0).unwrap();
    }

    #[test]
    fn a_wrong_ca_key_name_or_mode_is_refused_with_the_file() {
        let pki = fresh("bad");
        init(&pki, "test CA", 30).unwrap();
        let ip: IpAddr = "10.77.1.1".parse().unwrap();
        issue(&pki, "treatment", &[ip], &[], 10).unwrap();
        issue(&pki, "beam", &["10.77.1.2".parse().unwrap()], &[], 10).unwrap();
        let other = fresh("other");
        init(&other, "another CA", 30).unwrap();

        let says = |r: anyhow::Result<CertificateFacts>| format!("{:#}", r.err().unwrap());
        let e = says(verify(
            &other.ca(),
            &pki.cert("treatment"),
            &pki.key("treatment"),
            &[],
        ));
        assert!(e.contains("not issued by the CA"), "{e}");
        let e = says(verify(
            &pki.ca(),
            &pki.cert("treatment"),
            &pki.key("beam"),
            &[],
        ));
        assert!(e.contains("beam.key: not the key of"), "{e}");
        let e = says(verify(
            &pki.ca(),
            &pki.cert("treatment"),
            &pki.key("treatment"),
            &["10.77.2.1".into()],
        ));
        assert!(e.contains("does not name 10.77.2.1"), "{e}");
        assert!(e.contains("it names 10.77.1.1"), "{e}");
        let e = says(verify(
            &pki.cert("beam"),
            &pki.cert("treatment"),
            &pki.key("treatment"),
            &[],
        ));
        assert!(e.contains("not a CA certificate"), "{e}");
        fs::set_permissions(pki.key("beam"), fs::Permissions::from_mode(0o644)).unwrap();
        let e = says(verify(&pki.ca(), &pki.cert("beam"), &pki.key("beam"), &[]));
        assert!(e.contains("readable by group or others"), "{e}");
        assert!(issue(&pki, "no-address", &[], &[], 10).is_err());
        assert!(issue(&pki, "../escape", &[ip], &[], 10).is_err());
        fs::remove_dir_all(&pki.0).unwrap();
        fs::remove_dir_all(&other.0).unwrap();
    }
}
