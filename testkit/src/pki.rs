//! Certificates for the TLS tests, made with rcgen: a CA, and leaf certificates for TLS
//! server and client use with the names given.

use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use std::path::{Path, PathBuf};

/// A certificate authority: its certificate's file and the issuer that signs leaves.
pub struct Ca {
    /// `<name>-ca.pem`.
    pub cert_path: PathBuf,
    issuer: Issuer<'static, KeyPair>,
}

/// A CA named `name`, its certificate written into `dir`.
pub fn make_ca(dir: &Path, name: &str) -> Ca {
    let mut params = CertificateParams::new(Vec::<String>::new()).expect("CA params");
    params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    params.distinguished_name.push(DnType::CommonName, name);
    params.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    let key = KeyPair::generate().expect("CA key");
    let cert = params.self_signed(&key).expect("self-sign CA");
    let cert_path = dir.join(format!("{name}-ca.pem"));
    std::fs::write(&cert_path, cert.pem()).expect("write CA");
    Ca {
        cert_path,
        issuer: Issuer::new(params, key),
    }
}

/// A leaf certificate's files, and the root CA its holder trusts.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LeafFiles {
    /// The CA certificate the holder trusts.
    pub root_ca: PathBuf,
    /// `<cn>.crt.pem`.
    pub cert: PathBuf,
    /// `<cn>.key.pem`.
    pub key: PathBuf,
}

/// A leaf with common name `cn` for the host names `sans`, signed by `ca`, written into
/// `dir` as `<cn>.crt.pem` and `<cn>.key.pem`; its holder trusts `trust`.
pub fn make_leaf(dir: &Path, cn: &str, sans: &[&str], ca: &Ca, trust: &Path) -> LeafFiles {
    let names: Vec<String> = sans.iter().map(|s| (*s).to_owned()).collect();
    let mut params = CertificateParams::new(names).expect("leaf params");
    params.distinguished_name.push(DnType::CommonName, cn);
    params.use_authority_key_identifier_extension = true;
    params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    params.extended_key_usages = vec![
        ExtendedKeyUsagePurpose::ServerAuth,
        ExtendedKeyUsagePurpose::ClientAuth,
    ];
    let key = KeyPair::generate().expect("leaf key");
    let cert = params.signed_by(&key, &ca.issuer).expect("sign leaf");
    let stem = dir.join(cn);
    let cert_path = stem.with_extension("crt.pem");
    let key_path = stem.with_extension("key.pem");
    std::fs::write(&cert_path, cert.pem()).expect("write cert");
    std::fs::write(&key_path, key.serialize_pem()).expect("write key");
    LeafFiles {
        root_ca: trust.to_path_buf(),
        cert: cert_path,
        key: key_path,
    }
}
