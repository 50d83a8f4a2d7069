//! The cloud stores the exchange and fleet tests run on beside `file://` and `memory://`: S3 (a
//! moto server under `scripts/with_s3.sh`) and Azure Blob Storage (Azurite under
//! `scripts/with_azurite.sh`), each found from the variables its wrapper exports. A store whose
//! variables are missing is a failure where its `FIL_REQUIRE_*` variable is set (CI sets both),
//! and a note on stderr otherwise (the test then passes without running).
//!
//! `gs://` has no store here: no emulator of the API object_store's GCS client speaks is
//! installable on this machine (README, Online FIL).

/// A kind of cloud store.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Cloud {
    /// `s3://`, from `FIL_S3_URL` and `AWS_ENDPOINT` (scripts/with_s3.sh).
    S3,
    /// `az://`, from `FIL_AZ_URL` and, for the emulator, `AZURITE_BLOB_STORAGE_URL`
    /// (scripts/with_azurite.sh).
    Azure,
}

impl Cloud {
    /// Every cloud store the suite runs on.
    pub const ALL: [Cloud; 2] = [Cloud::S3, Cloud::Azure];

    /// A short name, for scratch folders and messages.
    pub fn name(self) -> &'static str {
        match self {
            Cloud::S3 => "s3",
            Cloud::Azure => "azure",
        }
    }

    /// The variable naming the base URL (bucket or container, and a prefix).
    fn url_var(self) -> &'static str {
        match self {
            Cloud::S3 => "FIL_S3_URL",
            Cloud::Azure => "FIL_AZ_URL",
        }
    }

    /// The variable that makes a missing store a failure.
    fn require_var(self) -> &'static str {
        match self {
            Cloud::S3 => "FIL_REQUIRE_S3",
            Cloud::Azure => "FIL_REQUIRE_AZURE",
        }
    }

    fn wrapper(self) -> &'static str {
        match self {
            Cloud::S3 => "scripts/with_s3.sh",
            Cloud::Azure => "scripts/with_azurite.sh",
        }
    }

    /// The variables that point this store's client at the HTTP server `endpoint` instead
    /// (`http://host:port`: a proxy in front of the real one, or a port where nothing listens).
    pub fn endpoint_env(self, endpoint: &str) -> Vec<(&'static str, String)> {
        match self {
            Cloud::S3 => vec![
                ("AWS_ENDPOINT", endpoint.to_string()),
                ("AWS_ALLOW_HTTP", "true".into()),
            ],
            // object_store's emulator mode reads the blob service's URL from this variable.
            Cloud::Azure => vec![
                ("AZURE_STORAGE_USE_EMULATOR", "true".into()),
                ("AZURITE_BLOB_STORAGE_URL", endpoint.to_string()),
                ("AZURE_ALLOW_HTTP", "true".into()),
            ],
        }
    }

    /// A complete environment for a store of this kind at `endpoint` where no server need run
    /// (credentials included): for tests of an unreachable store.
    pub fn offline_env(self, endpoint: &str) -> Vec<(&'static str, String)> {
        let mut env = self.endpoint_env(endpoint);
        if self == Cloud::S3 {
            for (k, v) in [
                ("AWS_ACCESS_KEY_ID", "fil-test"),
                ("AWS_SECRET_ACCESS_KEY", "fil-test"),
                ("AWS_REGION", "us-east-1"),
            ] {
                env.push((k, v.into()));
            }
        }
        env
    }

    /// A URL of this kind on which nothing is stored (for unreachable-store tests).
    pub fn nowhere(self) -> &'static str {
        match self {
            Cloud::S3 => "s3://fil-nowhere/x",
            Cloud::Azure => "az://fil-nowhere/x",
        }
    }

    /// The store, or `None` with a note on stderr when its variables are not set; panics
    /// where they are not set but the store is required.
    pub fn store(self) -> Option<Store> {
        let base = std::env::var(self.url_var()).unwrap_or_default();
        if base.is_empty() {
            if std::env::var_os(self.require_var()).is_some() {
                panic!(
                    "{} is set but {} names no {} store (run the tests under {})",
                    self.require_var(),
                    self.url_var(),
                    self.name(),
                    self.wrapper()
                );
            }
            eprintln!(
                "{} test not run: {} is not set (run it under {})",
                self.name(),
                self.url_var(),
                self.wrapper()
            );
            return None;
        }
        let var = |k: &str| std::env::var(k).ok().filter(|v| !v.is_empty());
        let endpoint = match self {
            Cloud::S3 => var("AWS_ENDPOINT"),
            // The emulator's default address where its variable is not set, as object_store.
            Cloud::Azure => var("AZURE_STORAGE_USE_EMULATOR").map(|_| {
                var("AZURITE_BLOB_STORAGE_URL").unwrap_or_else(|| "http://127.0.0.1:10000".into())
            }),
        };
        Some(Store {
            cloud: self,
            base: base.trim_end_matches('/').to_string(),
            endpoint,
        })
    }
}

/// A cloud store to run a test on.
#[derive(Clone, Debug)]
pub struct Store {
    pub cloud: Cloud,
    /// The base URL (`s3://bucket/prefix`, `az://container/prefix`), without a trailing `/`.
    pub base: String,
    /// The HTTP server the client talks to, where it is a local one (`AWS_ENDPOINT`, Azurite's
    /// URL); `None` for the provider's own endpoints.
    pub endpoint: Option<String>,
}

impl Store {
    /// A fresh URL under the base for one test (`BASE/TAG-NANOS`): the server may outlive a run
    /// and tests run concurrently.
    pub fn fresh(&self, tag: &str) -> String {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |t| t.as_nanos());
        format!("{}/{tag}-{nanos}", self.base)
    }
}
