// Writes the small random-weight test model (test_model.h) as version 1 of
// <root>/<name>, for tests that run the server binary (the Python client test).
//   make_test_model <root> <name>
#include <cstdio>

#include "engine/checkpoint/model_dir.h"
#include "test_model.h"

int main(int argc, char** argv) {
  if (argc != 3) {
    std::fprintf(stderr, "usage: make_test_model <root> <name>\n");
    return 2;
  }
  absl::StatusOr<int64_t> v =
      undriven::PublishVersion(argv[1], argv[2], 1, undriven::testing_util::MakeTestModel(1, true));
  if (!v.ok()) {
    std::fprintf(stderr, "make_test_model: %s\n", std::string(v.status().message()).c_str());
    return 1;
  }
  return 0;
}
