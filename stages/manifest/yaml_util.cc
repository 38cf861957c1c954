#include "stages/manifest/yaml_util.h"

#include <yaml-cpp/depthguard.h>

#include <cstdlib>
#include <filesystem>
#include <map>

namespace xvc {

YAML::Node LoadYamlFile(const std::string& path) {
  if (!std::filesystem::exists(path)) throw DataError(path, "", "file does not exist");
  try {
    return YAML::LoadFile(path);
  } catch (const YAML::DeepRecursion& e) {
    // yaml-cpp's own message for this is "bad file".
    throw DataError(path, LineLocation(e.mark.line + 1),
                    "nested more than " + std::to_string(e.depth() - 1) +
                        " levels deep (lists or mappings inside each other)");
  } catch (const YAML::ParserException& e) {
    throw DataError(path, LineLocation(e.mark.line + 1), "YAML syntax error: " + e.msg);
  } catch (const YAML::BadFile&) {
    throw DataError(path, "", "cannot read file");
  }
}

void CheckYamlKeys(const std::string& path, const YAML::Node& map,
                   const std::set<std::string>& allowed, const std::string& where) {
  if (!map.IsMap())
    throw DataError(path, LineLocation(YamlLine(map)),
                    where + " must be a mapping of keys to values");
  std::map<std::string, int> seen;  // key -> its line
  for (auto it = map.begin(); it != map.end(); ++it) {
    if (!it->first.IsScalar())
      throw DataError(path, LineLocation(YamlLine(it->first)),
                      "a key in " + where + " must be a plain word, not a list or mapping");
    const std::string key = it->first.as<std::string>();
    const auto [earlier, first] = seen.emplace(key, YamlLine(it->first));
    if (!first)
      throw DataError(path, LineLocation(YamlLine(it->first)),
                      "key '" + key + "' is given twice in " + where + " (first on line " +
                          std::to_string(earlier->second) + ")");
    if (!allowed.count(key)) {
      std::string list;
      for (const auto& a : allowed) list += (list.empty() ? "" : ", ") + a;
      throw DataError(path, LineLocation(YamlLine(it->first)),
                      "unknown key '" + key + "' in " + where + " (allowed: " + list + ")");
    }
  }
}

std::string YamlString(const std::string& path, const YAML::Node& map, const std::string& key,
                       bool required, const std::string& fallback) {
  const YAML::Node node = map[key];
  if (!node) {
    if (required)
      throw DataError(path, LineLocation(YamlLine(map)), "missing required key '" + key + "'");
    return fallback;
  }
  if (!node.IsScalar())
    throw DataError(path, LineLocation(YamlLine(node)), "key '" + key + "': expected a string");
  return node.as<std::string>();
}

std::vector<std::string> YamlStringList(const std::string& path, const YAML::Node& map,
                                        const std::string& key) {
  const YAML::Node node = map[key];
  std::vector<std::string> values;
  if (!node) return values;
  if (!node.IsSequence())
    throw DataError(path, LineLocation(YamlLine(node)),
                    "key '" + key + "': expected a list of strings");
  for (const YAML::Node& item : node) {
    if (!item.IsScalar())
      throw DataError(path, LineLocation(YamlLine(item)),
                      "key '" + key + "': every item must be a string");
    values.push_back(item.as<std::string>());
  }
  return values;
}

std::string ExpandEnvironment(const std::string& path, int line, const std::string& value) {
  std::string expanded;
  for (size_t i = 0; i < value.size(); ++i) {
    if (value[i] == '$' && i + 1 < value.size() && value[i + 1] == '{') {
      const size_t end = value.find('}', i);
      if (end == std::string::npos)
        throw DataError(path, LineLocation(line), "unterminated ${ in '" + value + "'");
      const std::string name = value.substr(i + 2, end - i - 2);
      const char* env = std::getenv(name.c_str());
      if (!env)
        throw DataError(path, LineLocation(line),
                        "environment variable " + name + " (used in '" + value + "') is not set");
      expanded += env;
      i = end;
    } else {
      expanded += value[i];
    }
  }
  return expanded;
}

std::vector<std::pair<std::string, std::string>> UnsetVariables(const std::string& path,
                                                                const YAML::Node& node) {
  std::vector<std::pair<std::string, std::string>> unset;
  if (node.IsScalar()) {
    const std::string& value = node.Scalar();
    for (size_t at = value.find("${"); at != std::string::npos; at = value.find("${", at + 2)) {
      const size_t end = value.find('}', at);
      if (end == std::string::npos) break;  // ExpandEnvironment names it where it is read
      const std::string name = value.substr(at + 2, end - at - 2);
      if (!std::getenv(name.c_str()))
        unset.push_back({name, path + ":line " + std::to_string(YamlLine(node))});
    }
  } else if (node.IsMap()) {
    for (const auto& entry : node) {
      auto more = UnsetVariables(path, entry.second);
      unset.insert(unset.end(), more.begin(), more.end());
    }
  } else if (node.IsSequence()) {
    for (const YAML::Node& item : node) {
      auto more = UnsetVariables(path, item);
      unset.insert(unset.end(), more.begin(), more.end());
    }
  }
  return unset;
}

std::string ResolvePath(const std::string& path, int line, const std::string& value,
                        const std::string& base_dir) {
  std::filesystem::path p(ExpandEnvironment(path, line, value));
  if (p.is_relative()) p = std::filesystem::path(base_dir) / p;
  return p.lexically_normal().string();
}

}  // namespace xvc
