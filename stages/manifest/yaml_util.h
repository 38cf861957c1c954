#pragma once
// Strict reading of xvc's YAML files (workflows, dataset manifests): every unknown key and every
// value of the wrong type is an error naming the file, the line and the key.

#include <yaml-cpp/yaml.h>

#include <set>
#include <string>
#include <utility>
#include <vector>

#include "geometry/error.h"

namespace xvc {

// Loads a YAML file; a syntax error becomes DataError with the file and line.
YAML::Node LoadYamlFile(const std::string& path);

// 1-based line of a node, for messages.
inline int YamlLine(const YAML::Node& node) { return node.Mark().line + 1; }

// Throws DataError for any key of `map` not in `allowed` (listing the allowed keys), or when `map`
// is not a map.
void CheckYamlKeys(const std::string& path, const YAML::Node& map,
                   const std::set<std::string>& allowed, const std::string& where);

// Typed getters: DataError(path, line, "key 'k': expected <type>, got '<value>'") on a wrong type;
// `required` keys that are missing are errors too.
std::string YamlString(const std::string& path, const YAML::Node& map, const std::string& key,
                       bool required, const std::string& fallback = "");
std::vector<std::string> YamlStringList(const std::string& path, const YAML::Node& map,
                                        const std::string& key);

// Expands ${NAME} from the environment in `value`; an unset variable is a DataError naming the file
// (`path`) and line.
std::string ExpandEnvironment(const std::string& path, int line, const std::string& value);

// Every ${NAME} in the scalar values of `node` (at any depth; not in keys) whose variable the
// environment does not set, as {NAME, "<path>:line N"}, in file order: so that a user learns of all
// of them at once, not one per attempt.
std::vector<std::pair<std::string, std::string>> UnsetVariables(const std::string& path,
                                                                const YAML::Node& node);

// Expands ${NAME} from the environment (an unset variable is a DataError) and resolves a relative
// path against `base_dir`.
std::string ResolvePath(const std::string& path, int line, const std::string& value,
                        const std::string& base_dir);

}  // namespace xvc
