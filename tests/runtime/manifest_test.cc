#include "stages/runtime/manifest.h"

#include <gtest/gtest.h>

#include <filesystem>

#include "geometry/error.h"
#include "tests/test_util.h"

namespace xvc {
namespace {

std::string ErrorOf(const std::string& path) {
  try {
    ReadManifest(path);
  } catch (const DataError& e) {
    return e.what();
  }
  return "";
}

// A manifest lists scenes explicitly or by glob; paths resolve relative to the manifest and through
// ${ENV}.
TEST(Manifest, ReadsListsAndGlobs) {
  test::TempDir dir;
  for (const char* s : {"41000001", "41000002", "52000001"})
    std::filesystem::create_directories(dir.path() / "raw" / s);
  test::WriteText(dir.File("m/a.yaml"),
                  "name: a\nkind: arkitscenes\nroot: ../raw\nscene_glob: \"41*\"\n");
  DatasetManifest m = ReadManifest(dir.File("m/a.yaml"));
  EXPECT_EQ(m.root, (dir.path() / "raw").string());
  EXPECT_EQ(m.scenes, (std::vector<std::string>{"41000001", "41000002"}));
  setenv("XVC_TEST_ROOT", dir.path().c_str(), 1);
  test::WriteText(
      dir.File("m/b.yaml"),
      "name: b\nkind: arkitscenes\nroot: ${XVC_TEST_ROOT}/raw\nscenes: [\"52000001\"]\n");
  m = ReadManifest(dir.File("m/b.yaml"));
  EXPECT_EQ(m.scenes, (std::vector<std::string>{"52000001"}));
}

// Unknown keys, wrong types, unknown kinds and roots that do not exist name the file, line and key.
TEST(Manifest, ErrorsNameFileLineAndKey) {
  test::TempDir dir;
  std::filesystem::create_directories(dir.path() / "raw" / "x");
  const std::string path = dir.File("m.yaml");
  test::WriteText(path, "name: a\nkind: arkitscenes\nroot: raw\nscenez: [x]\n");
  std::string e = ErrorOf(path);
  EXPECT_NE(e.find(path + ":line 4: unknown key 'scenez'"), std::string::npos) << e;
  test::WriteText(path, "name: a\nkind: megadepthh\nroot: raw\n");
  e = ErrorOf(path);
  EXPECT_NE(e.find(":line 2: key 'kind'"), std::string::npos) << e;
  test::WriteText(path, "name: a\nkind: arkitscenes\nroot: nowhere\n");
  e = ErrorOf(path);
  EXPECT_NE(e.find(":line 3: key 'root'"), std::string::npos) << e;
  EXPECT_NE(e.find("does not exist"), std::string::npos) << e;
  test::WriteText(path, "name: a\nkind: arkitscenes\nroot: raw\nscenes: {a: 1}\n");
  e = ErrorOf(path);
  EXPECT_NE(e.find(":line 4: key 'scenes': expected a list"), std::string::npos) << e;
  test::WriteText(path, "name: [a]\nkind: arkitscenes\nroot: raw\n");
  EXPECT_NE(ErrorOf(path).find("key 'name': expected a string"), std::string::npos);
  test::WriteText(path, "kind: arkitscenes\nroot: raw\n");
  EXPECT_NE(ErrorOf(path).find("missing required key 'name'"), std::string::npos);
  test::WriteText(path, "name: a\nkind: arkitscenes\nroot: raw\nscene_glob: \"zz*\"\n");
  EXPECT_NE(ErrorOf(path).find("matches no folder"), std::string::npos);
  test::WriteText(path, "name: a\n  kind: : arkitscenes\n");
  EXPECT_NE(ErrorOf(path).find("YAML syntax error"), std::string::npos);
  EXPECT_NE(ErrorOf(dir.File("none.yaml")).find("does not exist"), std::string::npos);
  unsetenv("XVC_UNSET_FOR_TEST");
  test::WriteText(path, "name: a\nkind: arkitscenes\nroot: ${XVC_UNSET_FOR_TEST}/raw\n");
  EXPECT_NE(ErrorOf(path).find("XVC_UNSET_FOR_TEST"), std::string::npos);
}

}  // namespace
}  // namespace xvc
