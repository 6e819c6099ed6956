// Reading protocol/vectors/*.tsv in the C++ tests: one header line naming the columns, then one
// vector per line, tab-separated; hex fields without separators.
#ifndef SL_TESTS_VECTOR_TSV_H
#define SL_TESTS_VECTOR_TSV_H

#include <gtest/gtest.h>

#include <cstdint>
#include <cstdlib>
#include <fstream>
#include <map>
#include <string>
#include <vector>

#ifndef SL_REPO_ROOT
#error "SL_REPO_ROOT must be defined (the repository root, a string literal)"
#endif

namespace sl_vectors {

inline std::vector<std::string> split(const std::string &s, char sep)
{
    std::vector<std::string> out;
    size_t start = 0;
    for (;;) {
        const size_t p = s.find(sep, start);
        if (p == std::string::npos) {
            out.push_back(s.substr(start));
            return out;
        }
        out.push_back(s.substr(start, p - start));
        start = p + 1;
    }
}

struct Table {
    std::vector<std::string> columns;
    std::vector<std::vector<std::string>> rows;
    std::string error;

    size_t col(const std::string &name) const
    {
        for (size_t i = 0; i < columns.size(); ++i) {
            if (columns[i] == name) return i;
        }
        ADD_FAILURE() << "no column '" << name << "'";
        return 0;
    }

    // The rows keyed by column name.
    std::vector<std::map<std::string, std::string>> maps() const
    {
        std::vector<std::map<std::string, std::string>> out;
        for (const auto &r : rows) {
            std::map<std::string, std::string> m;
            for (size_t i = 0; i < r.size(); ++i) m[columns[i]] = r[i];
            out.push_back(m);
        }
        return out;
    }
};

// protocol/vectors/<name>; on failure `error` says why and `rows` is empty.
inline Table read(const std::string &name)
{
    Table t;
    const std::string path = std::string(SL_REPO_ROOT) + "/protocol/vectors/" + name;
    std::ifstream f(path);
    if (!f) {
        t.error = "cannot open " + path;
        return t;
    }
    std::string line;
    bool header = true;
    while (std::getline(f, line)) {
        if (!line.empty() && line.back() == '\r') line.pop_back();
        if (line.empty()) continue;
        auto fields = split(line, '\t');
        if (header) {
            t.columns = fields;
            header = false;
        } else if (fields.size() != t.columns.size()) {
            t.error = path + ": a row has " + std::to_string(fields.size()) + " fields, the header " +
                      std::to_string(t.columns.size());
            t.rows.clear();
            return t;
        } else {
            t.rows.push_back(fields);
        }
    }
    return t;
}

inline std::vector<uint8_t> unhex(const std::string &h)
{
    std::vector<uint8_t> out;
    EXPECT_EQ(h.size() % 2u, 0u) << h;
    for (size_t i = 0; i + 1 < h.size(); i += 2) {
        out.push_back(static_cast<uint8_t>(std::strtoul(h.substr(i, 2).c_str(), nullptr, 16)));
    }
    return out;
}

}  // namespace sl_vectors

#endif
