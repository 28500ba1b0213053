// Server options for tests: the given models under `root`, the main and
// admin ports on free loopback ports, no polling (reloads only when asked).
#ifndef UNDRIVEN_TESTS_TEST_SERVER_H_
#define UNDRIVEN_TESTS_TEST_SERVER_H_

#include <string>
#include <vector>

#include "server/server.h"

namespace undriven {
namespace testing_util {

inline ServerOptions LoopbackServerOptions(const std::string& root,
                                           std::vector<std::string> models = {"face"}) {
  ServerOptions o;
  o.model_root = root;
  o.models = std::move(models);
  o.address = "127.0.0.1:0";
  o.admin_address = "127.0.0.1:0";
  o.poll_period = absl::ZeroDuration();
  return o;
}

}  // namespace testing_util
}  // namespace undriven

#endif  // UNDRIVEN_TESTS_TEST_SERVER_H_
