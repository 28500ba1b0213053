// API keys: who may call the service, and which sessions are whose.
//
// A keys file has one key a line, `key-id:secret[:admin]` (# comments and
// blank lines ignored); secrets are at least 16 characters, ids and secrets
// unique. Clients send `authorization: Bearer <secret>` metadata. Secrets are
// compared in constant time (the time depends on the secrets' lengths only,
// not on where they differ) against every key. Reload() re-reads the file
// (SIGHUP); a bad file keeps the keys in force.
//
// Without a keys file authentication is off: every caller is the anonymous
// principal, and may not call admin methods except on the admin port.
// Thread-safe.
#ifndef UNDRIVEN_SERVER_AUTH_H_
#define UNDRIVEN_SERVER_AUTH_H_

#include <cstdint>
#include <map>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"

namespace undriven {

struct ApiKey {
  std::string id;
  std::string secret;
  bool admin = false;
};

// Parses a keys file's text; errors name `source`:line.
absl::StatusOr<std::vector<ApiKey>> ParseApiKeys(absl::string_view text, absl::string_view source);

// True iff a == b; the time taken depends only on the two lengths.
bool ConstantTimeEquals(absl::string_view a, absl::string_view b);

// Who a call comes from.
struct Principal {
  std::string key_id;  // empty: anonymous (authentication off)
  bool admin = false;
  // What owns the sessions it creates: the key id and which secret of it
  // ("alice#3"), so that a new secret under the same id owns nothing of the
  // old one's. Empty when authentication is off.
  std::string owner;
};

// The key id part of an owner ("alice" of "alice#3"), for messages.
absl::string_view OwnerKeyId(absl::string_view owner);

class Authenticator {
 public:
  // `path` empty: authentication off.
  explicit Authenticator(std::string path);

  // (Re-)reads the keys file. On error the keys in force stay.
  absl::Status Reload();
  bool enabled() const { return !path_.empty(); }
  int num_keys() const;

  // The principal for an `authorization` metadata value ("Bearer <secret>");
  // Unauthenticated when keys are on and it names none. Anonymous when off.
  absl::StatusOr<Principal> Authenticate(absl::string_view authorization) const;

  // The owners of the keys in force (Principal::owner): a key that a reload
  // removed, or whose secret it changed, is not among them.
  std::set<std::string> Owners() const;

 private:
  struct Key {
    ApiKey key;
    std::string owner;  // id#serial
  };
  const std::string path_;
  mutable absl::Mutex mu_;
  std::shared_ptr<const std::vector<Key>> keys_ ABSL_GUARDED_BY(mu_);
  // Each (id, secret) pair ever loaded keeps its serial across reloads.
  std::map<std::pair<std::string, std::string>, uint64_t> serials_ ABSL_GUARDED_BY(mu_);
  uint64_t next_serial_ ABSL_GUARDED_BY(mu_) = 1;
};

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_AUTH_H_
