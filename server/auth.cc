#include "server/auth.h"

#include <set>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "engine/util/file.h"

namespace undriven {

bool ConstantTimeEquals(absl::string_view a, absl::string_view b) {
  const size_t n = std::max(a.size(), b.size());
  unsigned char diff = a.size() == b.size() ? 0 : 1;
  for (size_t i = 0; i < n; ++i) {
    const unsigned char x = i < a.size() ? static_cast<unsigned char>(a[i]) : 0;
    const unsigned char y = i < b.size() ? static_cast<unsigned char>(b[i]) : 0;
    diff |= x ^ y;
  }
  return diff == 0;
}

absl::StatusOr<std::vector<ApiKey>> ParseApiKeys(absl::string_view text, absl::string_view source) {
  std::vector<ApiKey> keys;
  std::set<std::string> ids, secrets;
  int line_no = 0;
  for (absl::string_view line : absl::StrSplit(text, '\n')) {
    ++line_no;
    line = absl::StripAsciiWhitespace(line);
    if (line.empty() || line[0] == '#') continue;
    const std::string where = absl::StrCat(source, ":", line_no, ": ");
    std::vector<std::string> parts = absl::StrSplit(line, ':');
    if (parts.size() < 2 || parts.size() > 3 || (parts.size() == 3 && parts[2] != "admin")) {
      return absl::InvalidArgumentError(
          absl::StrCat(where, "expected 'key-id:secret' or 'key-id:secret:admin'"));
    }
    ApiKey k{parts[0], parts[1], parts.size() == 3};
    if (k.id.empty()) return absl::InvalidArgumentError(absl::StrCat(where, "empty key id"));
    if (k.secret.size() < 16) {
      return absl::InvalidArgumentError(
          absl::StrCat(where, "the secret of key '", k.id, "' is shorter than 16"));
    }
    if (!ids.insert(k.id).second)
      return absl::InvalidArgumentError(absl::StrCat(where, "key id '", k.id, "' twice"));
    if (!secrets.insert(k.secret).second) {
      return absl::InvalidArgumentError(
          absl::StrCat(where, "the secret of key '", k.id, "' is another key's"));
    }
    keys.push_back(std::move(k));
  }
  if (keys.empty()) return absl::InvalidArgumentError(absl::StrCat(source, ": no keys"));
  return keys;
}

Authenticator::Authenticator(std::string path) : path_(std::move(path)) {}

absl::Status Authenticator::Reload() {
  if (path_.empty()) return absl::OkStatus();
  absl::StatusOr<std::string> text = ReadFile(path_);
  if (!text.ok()) return text.status();
  absl::StatusOr<std::vector<ApiKey>> keys = ParseApiKeys(*text, path_);
  if (!keys.ok()) return keys.status();
  absl::MutexLock l(&mu_);
  auto next = std::make_shared<std::vector<Key>>();
  for (ApiKey& k : *keys) {
    auto [it, added] = serials_.try_emplace({k.id, k.secret}, next_serial_);
    if (added) ++next_serial_;
    std::string owner = absl::StrCat(k.id, "#", it->second);
    next->push_back(Key{std::move(k), std::move(owner)});
  }
  keys_ = std::move(next);
  return absl::OkStatus();
}

std::set<std::string> Authenticator::Owners() const {
  absl::MutexLock l(&mu_);
  std::set<std::string> owners;
  if (keys_) {
    for (const Key& k : *keys_) owners.insert(k.owner);
  }
  return owners;
}

absl::string_view OwnerKeyId(absl::string_view owner) { return owner.substr(0, owner.rfind('#')); }

int Authenticator::num_keys() const {
  absl::MutexLock l(&mu_);
  return keys_ ? static_cast<int>(keys_->size()) : 0;
}

absl::StatusOr<Principal> Authenticator::Authenticate(absl::string_view authorization) const {
  if (path_.empty()) return Principal{};
  std::shared_ptr<const std::vector<Key>> keys;
  {
    absl::MutexLock l(&mu_);
    keys = keys_;
  }
  absl::string_view secret = authorization;
  if (!absl::ConsumePrefix(&secret, "Bearer ") || !keys) {
    return absl::UnauthenticatedError(
        "an API key is required: send 'authorization: Bearer <secret>'");
  }
  // Every key is compared, whichever matches: no early exit.
  const Key* found = nullptr;
  for (const Key& k : *keys) {
    if (ConstantTimeEquals(secret, k.key.secret)) found = &k;
  }
  if (found == nullptr) return absl::UnauthenticatedError("unknown API key");
  return Principal{found->key.id, found->key.admin, found->owner};
}

}  // namespace undriven
